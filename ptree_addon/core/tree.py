"""``ProbabilityTree``: McCool & Harwood's probability tree over a regular k-D grid.

Coordinates. The tree lives in the grid's index space; ``bounds`` carry it to world space. On axis
i, voxel j is the half-open interval [b_j, b_{j+1}) with b_j = low_i + j * w_i, w_i = (high_i -
low_i) / n_i, and b_0 = low_i, b_n = high_i exactly. Every world coordinate is mapped to its voxel
by those same boundaries (``voxel_index``), so a sample drawn in voxel j is in voxel j when looked up
again, to the last bit. A coordinate exactly on a voxel boundary (a split plane) belongs to the
upper voxel; ``high`` itself belongs to the last voxel (the box is closed there).

Smoothing. ``generate``, ``unify``, ``sample``, ``density`` and ``marginal`` take ``order``: 0 (the
default) is the piecewise-constant tree, 1 and 2 its linear and quadratic B-spline reconstruction
through the voxel centres, sampled by adding uniform offsets of one voxel width (section 8's urn
interpretation; the why and the boundary treatment are in ``ptree_addon.core.smooth``).
"""
from __future__ import annotations

from collections import OrderedDict

import numpy as np

from . import patterns as _patterns
from . import smooth as _smooth
from .build import build, split_thresholds
from .descend import Levels, descend
from .errors import PTreeError
from .patterns import ONE_MINUS_EPSILON

_PLANE_CACHE = 32      # restricted trees kept per tree (one per plane, i.e. per voxel layer)


def _describe_index(flat_index: int, shape) -> str:
    return str(tuple(int(i) for i in np.unravel_index(flat_index, shape)))


def _validate_grid(values) -> np.ndarray:
    try:
        grid = np.asarray(values)
    except Exception as exc:                                   # ragged lists and the like
        raise PTreeError(f"values cannot be read as an array: {exc}") from None
    if grid.dtype == object or grid.dtype.kind not in "biuf":
        raise PTreeError(f"values must be real numbers, got dtype {grid.dtype}")
    if grid.ndim == 0:
        raise PTreeError("values is a 0-d scalar; a grid needs at least one axis (k >= 1)")
    if grid.size == 0:
        raise PTreeError(f"values is empty (shape {grid.shape}); every axis needs >= 1 voxel")
    if grid.dtype.kind == "b" or grid.dtype.itemsize < 4 or grid.dtype.kind in "iu":
        grid = grid.astype(np.float64)
    if grid.dtype.kind == "f":
        finite = np.isfinite(grid)
        if not finite.all():
            nan = int(np.isnan(grid).sum())
            inf = int(grid.size - finite.sum() - nan)
            first = int(np.flatnonzero(~finite.reshape(-1))[0])
            raise PTreeError(
                f"values has {nan} NaN and {inf} infinite entries; the first is at index "
                f"{_describe_index(first, grid.shape)}; replace them (e.g. np.nan_to_num) first")
    negative = grid < 0
    if negative.any():
        count = int(negative.sum())
        first = int(np.flatnonzero(negative.reshape(-1))[0])
        raise PTreeError(
            f"values has {count} negative entries (minimum {float(grid.min())!r}, first at "
            f"{_describe_index(first, grid.shape)}); an importance must be >= 0: take "
            "np.abs or np.clip(values, 0, None) first")
    if not grid.any():
        raise PTreeError(f"values is all zero (shape {grid.shape}): nothing to sample")
    return grid


def _validate_bounds(bounds, k: int, shape) -> np.ndarray:
    if bounds is None:
        b = np.zeros((k, 2))
        b[:, 1] = 1.0
        return b
    try:
        b = np.array(bounds, dtype=np.float64)
    except (TypeError, ValueError):
        raise PTreeError(f"bounds must be a (k, 2) array of numbers, got {bounds!r}") from None
    if b.shape != (k, 2):
        raise PTreeError(f"bounds must have shape ({k}, 2) for a {k}-D grid, got {b.shape}")
    if not np.isfinite(b).all():
        raise PTreeError(f"bounds must be finite, got {b.tolist()}")
    bad = np.flatnonzero(b[:, 1] <= b[:, 0])
    if bad.size:
        a = int(bad[0])
        raise PTreeError(f"bounds on axis {a} have high <= low "
                         f"({float(b[a, 1])!r} <= {float(b[a, 0])!r})")
    n = np.array(shape, dtype=np.float64)
    width = (b[:, 1] - b[:, 0]) / n
    ulp = np.spacing(np.maximum(np.abs(b[:, 0]), np.abs(b[:, 1])))
    bad = np.flatnonzero(width < 8 * ulp)
    if bad.size:
        a = int(bad[0])
        raise PTreeError(f"bounds on axis {a} are too narrow for {shape[a]} voxels: a voxel "
                         f"would be {float(width[a])!r} wide, under 8 float64 ulps; widen the box")
    return b


class ProbabilityTree:
    """A probability tree over a regular k-D grid: build, ``generate``, ``unify``, ``density``.

    Build with :meth:`from_grid`. Attributes: ``k``, ``shape`` (of the grid), ``bounds`` (k, 2),
    ``tolerance``, ``error`` (exact L1 relative error of the tree against the grid), ``n_leaves``,
    ``n_nodes``, ``depth``, ``nbytes``.
    """

    def __init__(self, *args, **kwargs):
        raise TypeError("build a ProbabilityTree with ProbabilityTree.from_grid(values, ...)")

    # ----------------------------------------------------------------------------------- build
    @classmethod
    def from_grid(cls, values, bounds=None, tolerance: float = 0.0) -> "ProbabilityTree":
        """Build the tree of a non-negative grid ``values`` of shape (n_0, ..., n_{k-1}).

        ``bounds``: (k, 2) world box [low, high] per axis (None: the unit box). ``tolerance``:
        the relative L1 error allowed, sum|f - f~| / sum f. A full cell collapses into one leaf
        when a bottom-up bound on its own L1 error is at most ``tolerance`` times its mass
        (details in ``ptree_addon.core.build``), hence ``tree.error <= tolerance``; cells of zero
        mass and exactly constant cells always collapse, so ``tolerance=0`` is exact.
        """
        grid = _validate_grid(values)
        k = grid.ndim
        b = _validate_bounds(bounds, k, grid.shape)
        try:
            tol = float(tolerance)
        except (TypeError, ValueError):
            raise PTreeError(f"tolerance must be a number, got {tolerance!r}") from None
        if not np.isfinite(tol) or tol < 0:
            raise PTreeError(f"tolerance must be finite and >= 0, got {tolerance!r}")
        self = object.__new__(cls)
        self.k = k
        self.shape = tuple(int(n) for n in grid.shape)
        self.bounds = b
        self.bounds.setflags(write=False)
        self.tolerance = tol
        self._n = np.array(self.shape, dtype=np.int64)
        self._width = (b[:, 1] - b[:, 0]) / self._n
        built = build(grid, float(np.prod(self._width)), tol)
        self.error = float(built.error)
        self._levels = Levels(built.threshold, built.child, built.value, built.offsets,
                              built.axes, built.sizes)
        self._planes: OrderedDict = OrderedDict()
        self._smooth_cache: dict = {}      # lookup tables of ``smooth`` (built on first use)
        return self

    # ----------------------------------------------------------------------------- properties
    @property
    def depth(self) -> int:
        """Number of levels of splits (the root alone is depth 0)."""
        return int(len(self._levels.axes))

    @property
    def n_nodes(self) -> int:
        return int(self._levels.threshold.size)

    @property
    def n_leaves(self) -> int:
        """Leaves of the tree, including the collapsed zero-mass ones."""
        return int(np.isnan(self._levels.threshold).sum())

    @property
    def nbytes(self) -> int:
        """Bytes held by the tree's arrays (cached slice trees and smoothing tables included)."""
        tables = sum(t.nbytes for t in self._smooth_cache.values() if t is not None)
        return (self._levels.nbytes + tables
                + sum(p[0].nbytes for p in self._planes.values()))

    def __repr__(self) -> str:
        return (f"ProbabilityTree(shape={self.shape}, leaves={self.n_leaves}, depth={self.depth}, "
                f"tolerance={self.tolerance}, error={self.error:.3g}, nbytes={self.nbytes})")

    # ---------------------------------------------------------------------------- coordinates
    def _boundary(self, a: int, j):
        """World coordinate of the lower boundary of voxel j on axis a (b_0 = low, b_n = high)."""
        low, high = self.bounds[a]
        j = np.asarray(j)
        b = low + j * self._width[a]
        return np.where(j >= self._n[a], high, np.where(j <= 0, low, b))

    def voxel_index(self, x) -> np.ndarray:
        """(N, k) integer voxel indices of world points ``x`` (N, k), clipped to the grid."""
        x = self._check_points(x)
        return self._voxel_index(x)

    def _voxel_index(self, x: np.ndarray) -> np.ndarray:
        out = np.empty(x.shape, dtype=np.int64)
        for a in range(self.k):
            out[:, a] = self._axis_index(a, x[:, a])
        return out

    def _axis_index(self, a: int, xa):
        n = int(self._n[a])
        low = self.bounds[a, 0]
        with np.errstate(invalid="ignore"):
            j = np.floor((np.asarray(xa, dtype=np.float64) - low) / self._width[a])
        j = np.clip(np.nan_to_num(j), 0, n - 1).astype(np.int64)
        # The division may round across a boundary: correct against the boundaries themselves.
        for _ in range(2):
            j = np.where((xa < self._boundary(a, j)) & (j > 0), j - 1, j)
            j = np.where((xa >= self._boundary(a, j + 1)) & (j < n - 1), j + 1, j)
        return j

    def _positions(self, lv: Levels, node, corner, y, axes) -> np.ndarray:
        """World positions of in-leaf coordinates on ``axes``, inside the leaf's voxel, to the bit."""
        level = np.searchsorted(lv.offsets, node, side="right") - 1
        n = node.size
        x = np.empty((n, self.k))
        for a in axes:
            size = lv.sizes[level, a]
            xi = corner[a] + y[a] * size
            target = np.clip(np.floor(xi).astype(np.int64), corner[a], corner[a] + size - 1)
            target = np.minimum(target, self._n[a] - 1)
            xa = self.bounds[a, 0] + xi * self._width[a]
            lo = self._boundary(a, target)
            hi = np.nextafter(self._boundary(a, target + 1), -np.inf)
            x[:, a] = np.clip(xa, lo, hi)
        return x

    # ------------------------------------------------------------------------------- checking
    def _check_u(self, u, width: int, what: str = "u") -> np.ndarray:
        try:
            arr = np.asarray(u, dtype=np.float64)
        except (TypeError, ValueError):
            raise PTreeError(f"{what} must be an (N, {width}) array of numbers") from None
        if arr.ndim == 1 and width == 1:
            arr = arr[:, None]
        if arr.ndim != 2 or arr.shape[1] != width:
            raise PTreeError(f"{what} must have shape (N, {width}), got {arr.shape}")
        if arr.size and not (np.all(arr >= 0.0) and np.all(arr <= 1.0)):
            bad = ~((arr >= 0.0) & (arr <= 1.0))
            first = int(np.flatnonzero(bad.reshape(-1))[0])
            raise PTreeError(f"{what} must lie in [0, 1]; {int(bad.sum())} entries do not, the "
                             f"first is {float(arr.reshape(-1)[first])!r} at row {first // width}")
        # 1.0 is allowed and means the top of the interval: clamp to the largest double below 1.
        return np.minimum(arr, ONE_MINUS_EPSILON)

    def _check_points(self, x) -> np.ndarray:
        try:
            arr = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError):
            raise PTreeError(f"x must be an (N, {self.k}) array of numbers") from None
        if arr.ndim == 1 and arr.shape[0] == self.k:
            arr = arr[None, :]
        if arr.ndim != 2 or arr.shape[1] != self.k:
            raise PTreeError(f"x must have shape (N, {self.k}), got {arr.shape}")
        if np.isnan(arr).any():
            raise PTreeError(f"x has {int(np.isnan(arr).sum())} NaN entries")
        return arr

    def _check_fixed(self, fixed) -> dict:
        """{axis: voxel index} of the fixed axes; NaN marks a free axis."""
        try:
            f = np.asarray(fixed, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise PTreeError(f"fixed must be {self.k} numbers (NaN for a free axis), "
                             f"got {fixed!r}") from None
        if f.shape != (self.k,):
            raise PTreeError(f"fixed must have length {self.k} (NaN for a free axis), "
                             f"got {np.shape(fixed)}")
        out = {}
        for a in range(self.k):
            c = f[a]
            if np.isnan(c):
                continue
            low, high = self.bounds[a]
            if not (low <= c <= high):
                raise PTreeError(f"fixed coordinate {float(c)!r} on axis {a} is outside the box "
                                 f"[{float(low)!r}, {float(high)!r}]")
            out[a] = int(self._axis_index(a, np.array([c]))[0])
        return out, f

    # ------------------------------------------------------------------------------- sampling
    def generate(self, u, order: int = 0):
        """Warp uniforms ``u`` (N, k) in [0, 1] onto the density (the paper's Figure 4).

        Returns ``x`` (N, k) inside ``bounds`` and ``pdf`` (N,), the joint density at ``x``.
        The warp is monotone per level, so a stratified ``u`` stays stratified.

        ``order`` 1 or 2 samples the linear or quadratic B-spline reconstruction instead: ``u``
        is then (N, k * (1 + order)), the first k columns for the warp and then one block of k
        per offset (see ``smooth``), and ``pdf`` is the smoothed density, reflection included,
        which ``density(x, order)`` gives too.
        """
        order = _smooth.check_order(order)
        if order:
            u = self._check_u_order(u, self.k, order)
            node, corner, y = descend(self._levels, np.ascontiguousarray(u[:, :self.k].T))
            x = self._positions(self._levels, node, corner, y, range(self.k))
            _smooth.offset(self, x, u[:, self.k:], range(self.k), order)
            return x, _smooth.density(self, x, order)
        u = self._check_u(u, self.k)
        node, corner, y = descend(self._levels, np.ascontiguousarray(u.T))
        x = self._positions(self._levels, node, corner, y, range(self.k))
        return x, self._levels.value[node].copy()

    def _check_u_order(self, u, d: int, order: int, what: str = "u") -> np.ndarray:
        """u for ``order`` >= 1: (N, d * (1 + order)) columns, with a message that says so."""
        width = d * (1 + order)
        shape = np.shape(u)
        if len(shape) == 2 and shape[1] != width:
            raise PTreeError(
                f"{what} must have shape (N, {width}) for order={order}: {d} columns for the "
                f"warp, then {order} x {d} for the offsets ({d} * (1 + order) in all), got "
                f"{shape}")
        return self._check_u(u, width, what)

    def unify(self, u, fixed, exact: bool = True, order: int = 0):
        """Sample the free axes from the conditional density given the fixed ones (Figure 5).

        ``fixed``: length k, NaN for a free axis, a world coordinate for a fixed one. ``u`` is
        (N, k) (the fixed axes' columns are ignored) or (N, number of free axes). Returns ``x``
        with ``x[:, i] == fixed[i]`` exactly on fixed axes, and ``pdf``, the *joint* density at x
        (divide by :meth:`marginal` for the conditional one).

        ``exact=True`` descends a tree restricted to the fixed plane, whose masses are recomputed
        on the plane: it samples the true conditional of the tree's density. It is built once per
        plane (per voxel layer) and cached. ``exact=False`` is the paper's one-pass Figure 5: free
        splits use the whole node's p0, marginalised over the fixed axes inside the node, which is
        exact only where the density is separable in every node (it may even return pdf 0).

        ``order`` 1 or 2 samples the conditional of the smoothed density (see ``generate``): the
        plane lies between voxel-centre layers, so the conditional is the mixture of the
        neighbouring layers' restricted trees, each weighted by its plane mass times the B-spline
        weight of the fixed coordinates (layers mirrored at the faces, as in ``density``); the
        free axes then get their offsets. ``u`` is (N, d * (1 + order)) for d free axes (warp
        columns, then one block of d per offset) or (N, k * (1 + order)) laid out as in
        ``generate`` (the fixed axes' columns ignored). The layer is picked from the first free
        uniform, which is then rescaled within the picked layer's share and drives the warp as
        before: no extra dimension, and its strata map to the layers in order. ``pdf`` is the
        joint smoothed density; ``marginal(fixed, order)`` the smoothed marginal. Smoothing
        needs the layers' plane masses, so it requires ``exact=True``.
        """
        order = _smooth.check_order(order)
        if order:
            return self._unify_smooth(u, fixed, exact, order)
        fixed_idx, f = self._check_fixed(fixed)
        free = [a for a in range(self.k) if a not in fixed_idx]
        try:
            arr = np.asarray(u, dtype=np.float64)
        except (TypeError, ValueError):
            raise PTreeError(f"u must be an (N, {self.k}) or (N, {len(free)}) array of "
                             "numbers") from None
        if arr.ndim == 2 and arr.shape[1] == self.k and len(free) != self.k:
            arr = arr[:, free]
        if not free:                       # nothing to draw: N copies of the point
            x = np.tile(f, (arr.shape[0] if arr.ndim else 0, 1))
            return x, self.density(x)
        uf = self._check_u(arr, len(free))
        if not fixed_idx:
            return self.generate(uf)
        urows = np.full((self.k, uf.shape[0]), 0.5)
        urows[free] = uf.T
        if exact:
            lv, marg = self._plane(fixed_idx)
            if not marg > 0:
                raise PTreeError(self._zero_plane_message(f))
            node, corner, y = descend(lv, urows)
        else:
            lv = self._levels
            node, corner, y = descend(lv, urows, forced=fixed_idx)
            if node.size and not lv.value[node].any():
                raise PTreeError(self._zero_plane_message(f))
        x = self._positions(lv, node, corner, y, free)
        for a in fixed_idx:
            x[:, a] = f[a]
        return x, lv.value[node].copy()

    def _unify_smooth(self, u, fixed, exact: bool, order: int):
        fixed_idx, f = self._check_fixed(fixed)
        k = self.k
        free = [a for a in range(k) if a not in fixed_idx]
        d = len(free)
        if not exact:
            raise PTreeError(f"order={order} needs exact=True: the smoothed conditional mixes "
                             "the neighbouring layers by their plane masses, which only the "
                             "restricted (exact) trees provide")
        try:
            arr = np.asarray(u, dtype=np.float64)
        except (TypeError, ValueError):
            raise PTreeError(f"u must be an (N, {d * (1 + order)}) or (N, {k * (1 + order)}) "
                             "array of numbers") from None
        if arr.ndim == 2 and d < k and arr.shape[1] == k * (1 + order):
            arr = arr[:, [blk * k + a for blk in range(1 + order) for a in free]]
        if not free:                       # nothing to draw: N copies of the point
            x = np.tile(f, (arr.shape[0] if arr.ndim else 0, 1))
            return x, _smooth.density(self, x, order)
        if arr.ndim == 2 and arr.shape[1] != d * (1 + order):
            raise PTreeError(
                f"u must have shape (N, {d * (1 + order)}) for order={order} with {d} free "
                f"axes ({d} warp columns, then {order} x {d} offset columns), or "
                f"(N, {k * (1 + order)}) laid out as for generate; got {arr.shape}")
        uf = self._check_u(arr, d * (1 + order))
        if not fixed_idx:
            return self.generate(uf, order=order)
        layers = []
        for idx, weight in _smooth.layer_mixture(self, {a: f[a] for a in fixed_idx}, order):
            lv, marg = self._plane(idx)
            if weight * marg > 0:
                layers.append((lv, weight * marg))
        if not layers:
            raise PTreeError(self._zero_plane_message(f))
        pick, rest = _smooth.split_uniform(uf[:, 0], np.array([m for _, m in layers]))
        x = np.empty((uf.shape[0], k))
        for i in np.unique(pick):
            rows = np.flatnonzero(pick == i)
            lv = layers[i][0]
            urows = np.full((k, rows.size), 0.5)
            urows[free] = uf[rows, :d].T
            urows[free[0]] = rest[rows]
            node, corner, y = descend(lv, urows)
            x[rows[:, None], free] = self._positions(lv, node, corner, y, free)[:, free]
        for a in fixed_idx:
            x[:, a] = f[a]
        _smooth.offset(self, x, uf[:, d:], free, order)
        return x, _smooth.density(self, x, order)

    def _zero_plane_message(self, f) -> str:
        desc = ", ".join(f"axis {a} = {float(f[a])!r}" for a in range(self.k) if not np.isnan(f[a]))
        return (f"the slice {desc} passes through zero mass: no conditional distribution "
                "exists there; move the slice to where the importance is positive")

    def density(self, x, order: int = 0) -> np.ndarray:
        """(N,) joint density of the tree's approximation at world points ``x`` (N, k).

        It integrates to 1 over ``bounds`` and is 0 outside them. ``order`` 1 or 2: the smoothed
        density that ``generate(u, order)`` samples, a sum over the 2^k (3^k) voxels around x of
        their tree densities times tent (quadratic B-spline) weights, the grid mirrored at the
        faces (see ``smooth``).
        """
        order = _smooth.check_order(order)
        x = self._check_points(x)
        if order:
            return _smooth.density(self, x, order)
        inside = np.all((x >= self.bounds[:, 0]) & (x <= self.bounds[:, 1]), axis=1)
        j = self._voxel_index(x)
        forced = {a: np.ascontiguousarray(j[:, a]) for a in range(self.k)}
        node, _, _ = descend(self._levels, np.zeros((self.k, x.shape[0])), forced=forced)
        return np.where(inside, self._levels.value[node], 0.0)

    def marginal(self, fixed, order: int = 0) -> float:
        """Marginal density of the fixed coordinates: the joint density integrated over the free
        axes (so ``conditional = joint / marginal``). No fixed axis gives 1; all fixed, the
        joint density at the point. ``order``: of the smoothed density, the B-spline-weighted
        sum of the neighbouring layers' plane masses (mirrored at the faces)."""
        order = _smooth.check_order(order)
        fixed_idx, f = self._check_fixed(fixed)
        if not fixed_idx:
            return 1.0
        if len(fixed_idx) == self.k:
            return float(self.density(f[None, :], order=order)[0])
        if order:
            mixture = _smooth.layer_mixture(self, {a: f[a] for a in fixed_idx}, order)
            return float(sum(weight * self._plane(idx)[1] for idx, weight in mixture))
        return float(self._plane(fixed_idx)[1])

    def sample(self, n: int, seed=None, pattern: str = "sobol", fixed=None,
               return_pdf: bool = False, exact: bool = True, order: int = 0):
        """``n`` positions (n, k) drawn by warping a ``pattern`` of uniforms.

        ``pattern``: ``"random"``, ``"jitter"`` (one point in each of n equal-volume strata, any n)
        or ``"sobol"`` (scrambled Sobol', nested: the first n rows do not depend on how many are
        asked for). ``fixed`` as in :meth:`unify`. The same seed gives the same points everywhere.
        ``order`` as in :meth:`generate`: the pattern is asked for (1 + order) times as many
        dimensions, so one stratified point drives both the warp and the offsets.
        """
        order = _smooth.check_order(order)
        if pattern not in _patterns.PATTERNS:
            raise PTreeError(f"unknown pattern {pattern!r}: it must be one of "
                             f"{_patterns.PATTERNS}")
        seed = _patterns.resolve_seed(seed)
        if fixed is None:
            u = _patterns.points(pattern, n, self.k * (1 + order), seed)
            x, pdf = self.generate(u, order=order)
        else:
            fixed_idx, _ = self._check_fixed(fixed)
            d = (self.k - len(fixed_idx)) * (1 + order)
            u = _patterns.points(pattern, n, max(d, 1), seed)[:, :d]
            x, pdf = self.unify(u, fixed, exact=exact, order=order)
        return (x, pdf) if return_pdf else x

    # -------------------------------------------------------------------------- plane trees
    def _plane(self, fixed_idx: dict):
        """The tree restricted to a fixed plane (cached), and the plane's marginal density."""
        key = tuple(sorted(fixed_idx.items()))
        hit = self._planes.get(key)
        if hit is not None:
            self._planes.move_to_end(key)
            return hit
        result = self._restrict(fixed_idx)
        self._planes[key] = result
        if len(self._planes) > _PLANE_CACHE:
            self._planes.popitem(last=False)
        return result

    def _restrict(self, fixed_idx: dict):
        """Restrict the tree to the nodes meeting the plane, with masses recomputed on it.

        Splits of fixed axes become pass-throughs (the child containing the plane); the restricted
        tree keeps only the free splits. A leaf's mass on the plane is its joint density times its
        extent on the free axes; internal masses are sums, and thresholds are rebuilt from them as
        in ``build``. The descent is then the ordinary one, over free axes only.
        """
        lv = self._levels
        T, child, value = lv.threshold, lv.child, lv.value
        k = self.k
        free = [a for a in range(k) if a not in fixed_idx]
        cur = np.zeros(1, dtype=np.int64)
        r_nodes, r_axes, r_half, r_sizes = [], [], [], []
        for level in range(len(lv.axes)):
            a = int(lv.axes[level])
            h = int(lv.half[level])
            inner = ~np.isnan(T[cur])
            if a in fixed_idx:
                bit = 1 if fixed_idx[a] & h else 0
                cur = cur.copy()
                cur[inner] = child[cur[inner]] + bit
                continue
            r_nodes.append(cur)
            r_axes.append(a)
            r_half.append(h)
            r_sizes.append(lv.sizes[level])
            ci = child[cur[inner]].astype(np.int64)
            nxt = np.empty(2 * ci.size, dtype=np.int64)
            nxt[0::2] = ci
            nxt[1::2] = ci + 1
            cur = nxt
        r_nodes.append(cur)
        r_sizes.append(lv.sizes[len(lv.axes)])
        R = len(r_axes)

        # Bottom-up masses on the plane.
        inner = [~np.isnan(T[m]) for m in r_nodes]
        inner[R] = np.zeros(r_nodes[R].size, dtype=bool)
        masses = [None] * (R + 1)
        for r in range(R, -1, -1):
            m = r_nodes[r]
            extent = float(np.prod([r_sizes[r][a] * self._width[a] for a in free]))
            mass = value[m] * extent
            if r < R and inner[r].any():
                below = masses[r + 1]
                mass[inner[r]] = below[0::2] + below[1::2]
            masses[r] = mass
        marginal = float(masses[0][0])

        # Top-down thresholds and child pointers.
        thr_levels, child_levels = [], []
        offsets = [0]
        lo_u = np.zeros((k, 1))
        hi_u = np.ones((k, 1))
        start = 0
        for r in range(R + 1):
            n = r_nodes[r].size
            thr = np.full(n, np.nan)
            chi = start + np.arange(n, dtype=np.int64)
            if r < R and inner[r].any():
                a = r_axes[r]
                idx = np.flatnonzero(inner[r])
                m0 = masses[r + 1][0::2]
                m1 = masses[r + 1][1::2]
                lo, hi = lo_u[a, idx], hi_u[a, idx]
                t = split_thresholds(lo, hi, m0, m1)
                thr[idx] = t
                chi[idx] = start + n + 2 * np.arange(idx.size)
                new_lo = np.repeat(lo_u[:, idx], 2, axis=1)
                new_hi = np.repeat(hi_u[:, idx], 2, axis=1)
                new_hi[a, 0::2] = t
                new_lo[a, 1::2] = t
                lo_u, hi_u = new_lo, new_hi
            thr_levels.append(thr)
            child_levels.append(chi)
            start += n
            offsets.append(start)
        restricted = Levels(
            threshold=np.concatenate(thr_levels),
            child=np.concatenate(child_levels),
            value=value[np.concatenate(r_nodes)],
            offsets=np.array(offsets, dtype=np.int64),
            axes=np.array(r_axes, dtype=np.intp),
            sizes=np.array(r_sizes, dtype=np.int64).reshape(R + 1, k),
            half=np.array(r_half, dtype=np.int64),
        )
        return restricted, marginal
