"""``ProbabilityTree``: McCool & Harwood's probability tree over a regular k-D grid.

Coordinates. The tree lives in the grid's index space; ``bounds`` carry it to world space. On axis
i, voxel j is the half-open interval [b_j, b_{j+1}) with b_j = low_i + j * w_i, w_i = (high_i -
low_i) / n_i, and b_0 = low_i, b_n = high_i exactly. Every world coordinate is mapped to its voxel
by those same boundaries (``voxel_index``), so a sample drawn in voxel j is in voxel j when looked up
again, to the last bit. A coordinate exactly on a voxel boundary (a split plane) belongs to the
upper voxel; ``high`` itself belongs to the last voxel (the box is closed there). All of that is
``voxel_box.VoxelBox``.

Smoothing. ``generate``, ``unify``, ``sample``, ``density``, ``marginal`` and ``slab`` take
``order``: 0 (the default) is the piecewise-constant tree, 1 and 2 its linear and quadratic
B-spline reconstruction through the voxel centres (section 8), sampled by passing each sample's
position inside its voxel through the kernel's inverse CDF, from the same k uniforms (the why and
the boundary treatment are in ``ptree_addon.core.smooth``).

The core's modules use a tree through ``box`` (the ``VoxelBox``), ``levels`` (the ``Levels``
record), ``plane`` (a restricted tree and its marginal, cached) and ``table`` (derived lookup
tables, kept and counted in ``nbytes``): nothing else of its insides.
"""
from __future__ import annotations

import functools

import numpy as np

from . import checks
from . import curve as _curve
from . import layers as _layers
from . import patterns as _patterns
from . import smooth as _smooth
from .build import build
from .descend import descend, lookup
from .errors import PTreeError
from .levels import Levels
from .restrict import PlaneCache, restrict
from .voxel_box import VoxelBox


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
        the relative L1 error allowed, sum|f - f~| / sum f, and spent: the cells whose constant
        costs least error per weight become leaves, as many as keep the tree's exact error
        within it (details in ``ptree_addon.core.adaptive``), so ``tree.error <= tolerance``;
        cells of zero mass and exactly constant cells always collapse, so ``tolerance=0`` is
        exact.

        The tree reads its voxels' densities from the grid itself: a read-only ``values``
        (float32 or float64, C order) is kept as it is, without a copy (so do not write to its
        base afterwards); a writeable one is copied once.
        """
        grid = checks.grid_values(values)
        # The tree reads its voxel densities from the grid: it keeps a read-only array as it is
        # (nobody writes it) and copies one that could change under it.
        shared = isinstance(values, np.ndarray) and grid is values and not values.flags.writeable
        if grid is values and not shared:
            grid = grid.copy()
        box = VoxelBox.from_bounds(bounds, grid.shape)
        tol = checks.tolerance(tolerance)
        self = object.__new__(cls)
        self._box = box
        self.k = box.k
        self.shape = box.shape
        self.bounds = box.bounds
        self.tolerance = tol
        self._levels, error = build(grid, box.voxel_volume, tol, shared=shared)
        self.error = float(error)
        self._planes = PlaneCache(functools.partial(restrict, self._levels, width=box.width))
        self._smooth_cache: dict = {}      # lookup tables of ``smooth`` (made on first use)
        return self

    # ----------------------------------------------------------------------------- properties
    @property
    def depth(self) -> int:
        """Number of levels of splits (the root alone is depth 0)."""
        return self._levels.depth

    @property
    def n_nodes(self) -> int:
        return self._levels.n_nodes

    @property
    def n_leaves(self) -> int:
        """Leaves of the tree, including the collapsed zero-mass ones."""
        return self._levels.n_leaves

    @property
    def nbytes(self) -> int:
        """Bytes held by the tree's arrays (cached slice trees and smoothing tables included)."""
        tables = sum(t.nbytes for t in self._smooth_cache.values() if t is not None)
        return self._levels.nbytes + tables + self._planes.nbytes

    def __repr__(self) -> str:
        return (f"ProbabilityTree(shape={self.shape}, leaves={self.n_leaves}, depth={self.depth}, "
                f"tolerance={self.tolerance}, error={self.error:.3g}, nbytes={self.nbytes})")

    # --------------------------------------------------- what the core's modules use of a tree
    @property
    def box(self) -> VoxelBox:
        """The world box and its voxels: bounds, widths, index <-> world, faces."""
        return self._box

    @property
    def levels(self) -> Levels:
        """The built tree's node arrays and level schedule."""
        return self._levels

    def plane(self, fixed_idx: dict):
        """The tree restricted to the plane {axis: voxel index} (cached, see ``restrict``), and
        the plane's marginal density."""
        return self._planes.get(fixed_idx)

    def has_table(self, name: str) -> bool:
        """Whether the derived table ``name`` is made already (``table``)."""
        return name in self._smooth_cache

    def table(self, name: str, make):
        """The derived table ``name`` (it may be None), made by ``make()`` on first use and kept
        with the tree (counted in ``nbytes``)."""
        if name not in self._smooth_cache:
            self._smooth_cache[name] = make()
        return self._smooth_cache[name]

    def voxel_index(self, x) -> np.ndarray:
        """(N, k) integer voxel indices of world points ``x`` (N, k), clipped to the grid."""
        return self._box.voxel_index(checks.points(x, self.k))

    # ------------------------------------------------------------------------------- sampling
    def generate(self, u, order: int = 0):
        """Warp uniforms ``u`` (N, k) in [0, 1] onto the density (the paper's Figure 4).

        Returns ``x`` (N, k) inside ``bounds`` and ``pdf`` (N,), the joint density at ``x``.
        The warp is monotone per level, so a stratified ``u`` stays stratified.

        ``order`` 1 or 2 samples the linear or quadratic B-spline reconstruction instead, from
        the same (N, k) ``u``: each sample's position inside its voxel goes through the kernel's
        inverse CDF (see ``smooth``), so the smoothed warp is monotone too; ``pdf`` is then the
        smoothed density, reflection included, which ``density(x, order)`` gives too.
        """
        return self._generate(u, _smooth.check_order(order), True)

    def _generate(self, u, order: int, with_pdf: bool, checked: bool = False):
        if not checked:           # (our own pattern is in [0, 1) and the right width)
            u = checks.uniforms(u, self.k)
        # the order-0 density only where it is returned: a random read of the grid per sample
        x, pdf = descend(self._levels, u, self._box, range(self.k),
                         with_pdf=with_pdf and not order)
        if order:
            _smooth.spread(self, x, range(self.k), order)
            # the smoothed density costs (order + 1)^k voxel densities a point: only on request
            return x, _smooth.density(self, x, order) if with_pdf else None
        return x, pdf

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
        free axes are then spread by the kernel (as in ``generate``). ``u`` is (N, d) for d free
        axes or (N, k) (the fixed axes' columns ignored), for every order. The layer is picked
        from the first free
        uniform, which is then rescaled within the picked layer's share and drives the warp as
        before: no extra dimension, and its strata map to the layers in order. ``pdf`` is the
        joint smoothed density; ``marginal(fixed, order)`` the smoothed marginal. Smoothing
        needs the layers' plane masses, so it requires ``exact=True``.
        """
        order = _smooth.check_order(order)
        if order:
            return _smooth.unify(self, u, fixed, exact, order)
        return self._unify_constant(u, fixed, exact)

    def _unify(self, u, fixed, exact: bool, order: int, with_pdf: bool):
        if order:
            return _smooth.unify(self, u, fixed, exact, order, with_pdf)
        return self._unify_constant(u, fixed, exact)

    def _unify_constant(self, u, fixed, exact: bool):
        fixed_idx, f = checks.fixed(fixed, self._box)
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
        uf = checks.uniforms(arr, len(free))
        if not fixed_idx:
            return self.generate(uf)
        urows = np.full((self.k, uf.shape[0]), 0.5)
        urows[free] = uf.T
        if exact:
            lv, marg = self.plane(fixed_idx)
            if not marg > 0:
                raise PTreeError(checks.zero_plane_message(f))
            x, pdf = descend(lv, urows.T, self._box, free)
        else:
            x, pdf = descend(self._levels, urows.T, self._box, free, forced=fixed_idx)
            if pdf.size and not pdf.any():
                raise PTreeError(checks.zero_plane_message(f))
        for a in fixed_idx:
            x[:, a] = f[a]
        return x, pdf

    def slab(self, u, axis: int, lo: float, hi: float, order: int = 0):
        """Sample the density restricted to the slab ``lo <= x[axis] <= hi`` (world coordinates
        of the tree's box; clipped to it), exactly, for every ``order``.

        ``u``: (N, k) uniforms, for every order: ``u[:, 0]`` picks the voxel layer (by its mass
        inside the slab, inverse CDF, so its strata map to the layers in order) and the
        coordinate on ``axis`` within it, the other k - 1 columns drive the free axes through
        that layer's plane tree (as ``unify``; for order 1, 2 then spread by the kernel). Returns ``(x, joint, total)``: x (N, k) inside the slab, the joint density at x
        (``density(x, order)``) and the slab's mass (the integral of that density over the slab),
        so ``joint / total`` is the density of the restricted distribution. ``EmptySlabError``
        (a ``PTreeError``) when the slab holds no mass; a grid of one axis has no slabs.
        """
        order = _smooth.check_order(order)
        if order:
            return _smooth.slab(self, u, axis, lo, hi, order)
        return _layers.constant_slab(self, u, axis, lo, hi)

    def _sample_curve(self, n: int, seed: int, fixed, with_pdf: bool, exact: bool, order: int):
        """``sample(pattern="curve")``: (x, pdf), or None where the curve cannot do it."""
        k = self.k
        fixed_idx, f = ({}, None) if fixed is None else checks.fixed(fixed, self._box)
        if not fixed_idx:                  # no axis fixed (fixed None or all NaN): the grid's
            table = self.table("curve", lambda: _curve.full_table(self))
            u = _patterns.sobol_rows(n, _curve.dims(k), seed)
            x, pdf = _curve.place(self, table, u, range(k))
            if order:
                _smooth.spread(self, x, range(k), order)
                pdf = _smooth.density(self, x, order) if with_pdf else None
            return x, pdf
        free = [a for a in range(k) if a not in fixed_idx]
        if not exact or order or not free:
            return None
        planes = self.table("curve planes", lambda: PlaneCache(
            functools.partial(_curve.plane_table, self), _curve.PLANES_KEPT, _curve.table_bytes))
        table = planes.get(fixed_idx)
        if not table.flat.size:
            raise PTreeError(checks.zero_plane_message(f))
        u = _patterns.sobol_rows(n, _curve.dims(len(free)), seed)
        x, pdf = _curve.place(self, table, u, free, fixed_idx)
        for a in fixed_idx:
            x[:, a] = f[a]
        return x, pdf

    def density(self, x, order: int = 0) -> np.ndarray:
        """(N,) joint density of the tree's approximation at world points ``x`` (N, k).

        It integrates to 1 over ``bounds`` and is 0 outside them. ``order`` 1 or 2: the smoothed
        density that ``generate(u, order)`` samples, a sum over the 2^k (3^k) voxels around x of
        their tree densities times tent (quadratic B-spline) weights, the grid mirrored at the
        faces (see ``smooth``).
        """
        order = _smooth.check_order(order)
        x = checks.points(x, self.k)
        if order:
            return _smooth.density(self, x, order)
        inside = self._box.inside(x)
        j = self._box.voxel_index(x)
        return np.where(inside, lookup(self._levels, np.ascontiguousarray(j.T)), 0.0)

    def marginal(self, fixed, order: int = 0) -> float:
        """Marginal density of the fixed coordinates: the joint density integrated over the free
        axes (so ``conditional = joint / marginal``). No fixed axis gives 1; all fixed, the
        joint density at the point. ``order``: of the smoothed density, the B-spline-weighted
        sum of the neighbouring layers' plane masses (mirrored at the faces)."""
        order = _smooth.check_order(order)
        fixed_idx, f = checks.fixed(fixed, self._box)
        if not fixed_idx:
            return 1.0
        if len(fixed_idx) == self.k:
            return float(self.density(f[None, :], order=order)[0])
        if order:
            mixture = _smooth.layer_mixture(self, {a: f[a] for a in fixed_idx}, order)
            return float(sum(weight * self.plane(idx)[1] for idx, weight in mixture))
        return float(self.plane(fixed_idx)[1])

    def sample(self, n: int, seed=None, pattern: str = "sobol", fixed=None,
               return_pdf: bool = False, exact: bool = True, order: int = 0):
        """``n`` positions (n, k) drawn by warping a ``pattern`` of uniforms.

        ``pattern``: ``"random"``, ``"jitter"`` (one point in each of n equal-volume strata, any n)
        or ``"sobol"`` (scrambled Sobol', nested: the first n rows do not depend on how many are
        asked for). ``fixed`` as in :meth:`unify`. The same seed gives the same points everywhere.
        ``order`` as in :meth:`generate`: the same k-dimensional pattern for every order, so one
        stratified point drives the warp and the smoothing.

        ``"curve"`` does not descend the tree: one Sobol' coordinate walks an inverse CDF of the
        tree's density along the Hilbert curve of the box's cells, k more place the point in its
        cell (``ptree_addon.core.curve``; the table is built on first use and kept with the tree).
        Same density, exact pdf, nested, reproducible; ``order`` 1, 2 spread its points by the
        kernel as the tree's (``smooth.spread``). A slice (``fixed``) gets a curve over its voxel
        layer (built once per layer and kept) for ``exact=True`` and ``order=0``; the paper's
        one-pass unify (``exact=False``) and smoothed slices have no curve: they fall back to
        ``"sobol"`` (the same seed's Sobol' points).
        """
        order = _smooth.check_order(order)
        if pattern not in _patterns.PATTERNS:
            raise PTreeError(f"unknown pattern {pattern!r}: it must be one of "
                             f"{_patterns.PATTERNS}")
        seed = _patterns.resolve_seed(seed)
        if pattern == "curve":
            got = self._sample_curve(n, seed, fixed, return_pdf, exact, order)
            if got is not None:
                return got if return_pdf else got[0]
            pattern = "sobol"     # what the curve cannot do (see _sample_curve): Sobol' points
        if fixed is None:
            u = _patterns.rows(pattern, n, self.k, seed).T   # columns contiguous
            x, pdf = self._generate(u, order, return_pdf, checked=True)
        else:
            fixed_idx, _ = checks.fixed(fixed, self._box)
            d = self.k - len(fixed_idx)
            u = _patterns.rows(pattern, n, max(d, 1), seed)[:d].T
            x, pdf = self._unify(u, fixed, exact, order, return_pdf)
        return (x, pdf) if return_pdf else x
