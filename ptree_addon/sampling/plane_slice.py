"""Glyphs on any plane through a volume: the tree's own reconstruction restricted to the plane,
sampled exactly (no resampling), for every smoothing order.

The plane is a plane object's local XY plane, given as its world matrix; the volume's placement
is ``index_to_world``. Both maps are plain 4x4 matrices (no bpy here). In index space the plane
cuts the cells of a break grid into convex polygons (at most hexagons), and on each polygon the
reconstruction is simple:

* order 0: the voxels; the density is constant on each polygon. Polygons (fanned into
  triangles) are drawn by mass = voxel density x area, a point uniformly in the triangle: the
  exact restriction, and glyphs lie only in voxels with density.
* order 1: the cells between voxel centres (half cells at the faces); the tent reconstruction
  is trilinear in a cell, so a polynomial of total degree 3 on the plane.
* order 2: the voxels again; the quadratic B-spline is of degree 2 per axis in a voxel, degree 6
  on the plane.

For orders 1 and 2 the polygon masses are integrated exactly (a collapsed Gauss rule, exact for
the polynomial degree), and points are drawn by rejection from the envelope "max of the voxel
densities that reach the cell" (the B-spline weights sum to one, so it bounds the density):
exact, at the measured acceptance (meta["acceptance"]). The returned pdf is the restricted
density per unit world area: the density of the points drawn, to rounding.

The first uniform of a pattern point picks the triangle (inverse CDF, so its strata map to the
triangles in order) and, rescaled within the triangle's share, drives the point with the second:
a 2D pattern for order 0, as stratified as the plane's layout allows.
"""
from __future__ import annotations

import numpy as np

from ..core import PTreeError
from .regions import draw_until

#: corner c of a cell has bits (c >> 2 & 1, c >> 1 & 1, c & 1) on axes (0, 1, 2)
BITS = np.array([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)], dtype=np.float64)
EDGES = np.array([(c, c | (1 << (2 - a))) for a in range(3) for c in range(8)
                  if not c & (1 << (2 - a))])                          # (12, 2)
EDGE_AXIS = np.repeat(np.arange(3), 4)                                  # the axis of each edge
_GAUSS = {1: (3, 2), 2: (4, 4)}       # Gauss points in (u, v) exact for degree 3 and 6
_CHUNK = 1 << 16


class PlaneError(PTreeError):
    """The plane does not give a slice (degenerate, outside the volume, or on no density)."""


def plane_frame(plane_world, index_to_world):
    """The plane in index space: ``(o, p, q)`` with x = o + a p + b q for world-orthonormal
    plane coordinates (a, b) (a along the object's local X), and the world frame (O, e1, e2)."""
    P = np.asarray(plane_world, dtype=np.float64)
    M = np.asarray(index_to_world, dtype=np.float64)
    if P.shape != (4, 4) or M.shape != (4, 4) or not (np.all(np.isfinite(P))
                                                     and np.all(np.isfinite(M))):
        raise PlaneError("the plane and the volume placement must be finite 4x4 matrices")
    X, Y = P[:3, 0], P[:3, 1]
    normal = np.cross(X, Y)
    if np.linalg.norm(X) == 0 or np.linalg.norm(normal) <= 1e-12 * np.linalg.norm(X) \
            * max(np.linalg.norm(Y), 1e-300):
        raise PlaneError("the plane object is degenerate (its local X and Y axes are parallel "
                         "or scaled to 0): it defines no plane")
    e1 = X / np.linalg.norm(X)
    e2 = np.cross(normal / np.linalg.norm(normal), e1)
    A = M[:3, :3]
    if abs(np.linalg.det(A)) <= 1e-300:
        raise PlaneError("the volume's placement is degenerate (scaled to 0)")
    Ainv = np.linalg.inv(A)
    O = P[:3, 3]
    o = Ainv @ (O - M[:3, 3])
    return o, Ainv @ e1, Ainv @ e2, (O, e1, e2)


def breaks(n: int, order: int) -> np.ndarray:
    """Cell boundaries on an axis of n voxels where the reconstruction of ``order`` is one
    polynomial: the voxel faces (orders 0, 2), the voxel centres and the two faces (order 1)."""
    if order == 1:
        return np.concatenate(([0.0], np.arange(n) + 0.5, [float(n)]))
    return np.arange(n + 1, dtype=np.float64)


def cut_cells(shape, o, normal, order: int) -> np.ndarray:
    """(C, 3) break-grid indices of the cells the plane through ``o`` with ``normal`` meets
    (closed cells: touching ones included; they get no area). Cost: one column per cell of the
    two axes the plane is least steep over, so it follows the plane, not the volume."""
    br = [breaks(n, order) for n in shape]
    c = int(np.argmax(np.abs(normal)))
    e, f = [a for a in range(3) if a != c]
    ze = -normal[e] * (br[e] - o[e]) / normal[c]
    zf = -normal[f] * (br[f] - o[f]) / normal[c]
    lo = o[c] + np.minimum(ze[:-1], ze[1:])[:, None] + np.minimum(zf[:-1], zf[1:])[None, :]
    hi = o[c] + np.maximum(ze[:-1], ze[1:])[:, None] + np.maximum(zf[:-1], zf[1:])[None, :]
    bc = br[c]
    first = np.searchsorted(bc[1:], lo, side="left")
    last = np.minimum(np.searchsorted(bc[:-1], hi, side="right") - 1, bc.size - 2)
    count = np.maximum(last - first + 1, 0).ravel()
    ie, jf = np.unravel_index(np.repeat(np.arange(count.size), count), lo.shape)
    step = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    out = np.empty((count.sum(), 3), dtype=np.int64)
    out[:, e], out[:, f] = ie, jf
    out[:, c] = first.ravel()[np.repeat(np.arange(count.size), count)] + step
    return out


def _polygons(lo, hi, o, normal, D):
    """Plane x cell polygons, fanned into triangles: (T, 3, 3) vertices in index space, their
    (T,) world areas (all > 0) and (T,) the row of the cell each lies in. Everything is linear
    in the corners, so per cell only the corner values of h (signed distance) and of the plane
    coordinates (a, b) are formed; 3D points only for the triangles' vertices."""
    w = hi - lo
    h = ((lo - o) @ normal)[:, None] + (w * normal) @ BITS.T              # (m, 8)
    base = (lo - o) @ D.T                                                 # (m, 2)
    ca = base[:, :1] + (w * D[0]) @ BITS.T                                # (m, 8) plane a
    cb = base[:, 1:] + (w * D[1]) @ BITS.T                                # (m, 8) plane b
    e0, e1 = EDGES[:, 0], EDGES[:, 1]
    h0, h1 = h[:, e0], h[:, e1]
    cross = (h0 <= 0) != (h1 <= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(cross, h0 / (h0 - h1), 0.0)                          # (m, 12)
    pa = ca[:, e0] + t * (ca[:, e1] - ca[:, e0])
    pb = cb[:, e0] + t * (cb[:, e1] - cb[:, e0])
    cnt = cross.sum(1)
    inv = 1.0 / np.maximum(cnt, 1)
    ma, mb = (pa * cross).sum(1) * inv, (pb * cross).sum(1) * inv
    ang = np.arctan2(pb - mb[:, None], pa - ma[:, None])
    ang[~cross] = np.inf
    order = np.argsort(ang, axis=1)
    # the fan (0, i, i + 1) of each polygon, only where it has a triangle
    cell, i = np.nonzero(np.arange(2, 12)[None, :] < cnt[:, None])
    k = [order[cell, 0], order[cell, i + 1], order[cell, i + 2]]
    ua, ub = pa[cell, k[1]] - pa[cell, k[0]], pb[cell, k[1]] - pb[cell, k[0]]
    va, vb = pa[cell, k[2]] - pa[cell, k[0]], pb[cell, k[2]] - pb[cell, k[0]]
    area = 0.5 * np.abs(ua * vb - ub * va)
    keep = area > 0
    cell, k = cell[keep], [kk[keep] for kk in k]
    axis = EDGE_AXIS
    tri = np.empty((cell.size, 3, 3))
    for j, kk in enumerate(k):                 # the edge's start corner + t along its axis
        p = lo[cell] + BITS[e0[kk]] * w[cell]
        p[np.arange(cell.size), axis[kk]] += t[cell, kk] * w[cell, axis[kk]]
        tri[:, j] = p
    return tri, area[keep], cell


def _gauss(order: int):
    """Collapsed (Duffy) Gauss rule on the unit triangle: barycentric (xi, eta) and weights
    summing to 1/2, exact for total degree 3 (order 1) or 6 (order 2)."""
    mu, mv = _GAUSS[order]
    gu, wu = np.polynomial.legendre.leggauss(mu)
    gv, wv = np.polynomial.legendre.leggauss(mv)
    u, v = 0.5 * (gu + 1), 0.5 * (gv + 1)
    U, V = np.meshgrid(u, v, indexing="ij")
    W = np.outer(0.5 * wu, 0.5 * wv) * (1.0 - U)
    return U.ravel(), ((1.0 - U) * V).ravel(), W.ravel()


class Plane:
    """The plane's pieces in a tree: triangles (index space), their world areas, their cells,
    and per cell the density (order 0) or its envelope (orders 1, 2) and exact mass."""

    def __init__(self, tree, plane_world, index_to_world, order: int):
        if tree.k != 3:
            raise PlaneError("a plane object slices a 3D volume; this grid is "
                             f"{tree.k}D")
        self.tree, self.order = tree, int(order)
        o, p, q, self.world_frame = plane_frame(plane_world, index_to_world)
        normal = np.cross(p, q)
        normal /= np.linalg.norm(normal)
        D = np.linalg.pinv(np.stack([p, q], axis=1))                   # index -> (a, b)
        shape = np.array(tree.shape)
        cells = cut_cells(shape, o, normal, self.order)
        if cells.shape[0] == 0:
            raise PlaneError("the plane does not cut the volume: move or turn the plane object "
                             "into the volume's box")
        # the cells' densities (order 0) or envelopes first: empty space costs no polygons
        bound, taps = self._bounds(cells)
        full = bound > 0
        if not full.any():
            raise PlaneError("the plane meets the volume only where the glyph density is 0: "
                             "move it through the data")
        cells, bound = cells[full], bound[full]
        taps = taps[full] if taps is not None else None
        br = [breaks(n, self.order) for n in shape]
        tris, areas, owner = [], [], []
        for s in range(0, cells.shape[0], _CHUNK):
            idx = cells[s:s + _CHUNK]
            lo = np.stack([br[a][idx[:, a]] for a in range(3)], axis=1)
            hi = np.stack([br[a][idx[:, a] + 1] for a in range(3)], axis=1)
            tri, area, row = _polygons(lo, hi, o, normal, D)
            tris.append(tri)
            areas.append(area)
            owner.append(row + s)
        self.tri = np.concatenate(tris)
        self.area = np.concatenate(areas)
        used, self.cell_of = np.unique(np.concatenate(owner), return_inverse=True)
        if self.area.size == 0:
            raise PlaneError("the plane only touches the volume's density (no area): move it "
                             "through the data")
        self.cells, self.bound = cells[used], bound[used]
        self.taps = taps[used] if taps is not None else None
        self.lo = np.stack([br[a][self.cells[:, a]] for a in range(3)], axis=1)
        self.hi = np.stack([br[a][self.cells[:, a] + 1] for a in range(3)], axis=1)
        self.mass = self.bound[self.cell_of] * self.area if self.order == 0 else \
            self._exact_masses()
        self._weigh()

    def _bounds(self, cells):
        """Per cell: the density (order 0: constant on the voxel) or the largest voxel density
        reaching it (orders 1, 2: a bound, the B-spline weights sum to 1), and the taps."""
        tree, order = self.tree, self.order
        if order == 0:
            return tree.density(cells + 0.5), None
        shape = np.array(tree.shape)
        reach = np.arange(-1, 1) if order == 1 else np.arange(-1, 2)
        offs = np.stack(np.meshgrid(reach, reach, reach, indexing="ij"), -1).reshape(-1, 3)
        # break cell k reaches voxels k-1, k (order 1) or k-1 .. k+1 (order 2); a tap past a
        # face is the mirrored voxel, i.e. the face voxel itself
        taps = np.clip(cells[:, None, :] + offs[None], 0, shape - 1)
        flat = np.ravel_multi_index(tuple(taps.reshape(-1, 3).T), tuple(shape))
        uniq, inv = np.unique(flat, return_inverse=True)
        centres = np.stack(np.unravel_index(uniq, tuple(shape)), axis=1) + 0.5
        r = order + 1
        taps = tree.density(centres)[inv].reshape((-1, r, r, r))
        return taps.reshape(taps.shape[0], -1).max(1), taps

    def _weigh(self):
        self.envelope = self.bound[self.cell_of] * self.area
        self.total = float(self.mass.sum())
        if not self.total > 0:
            raise PlaneError("the plane meets the volume only where the glyph density is 0: "
                             "move it through the data")
        self.acceptance = self.total / float(self.envelope.sum())

    def _exact_masses(self) -> np.ndarray:
        xi, eta, w = _gauss(self.order)
        out = np.empty(self.area.size)
        for s in range(0, self.area.size, _CHUNK):
            t = self.tri[s:s + _CHUNK]
            x = (t[:, None, 0] + xi[None, :, None] * (t[:, None, 1] - t[:, None, 0])
                 + eta[None, :, None] * (t[:, None, 2] - t[:, None, 0]))
            c = np.repeat(self.cell_of[s:s + _CHUNK], xi.size)
            g = self.smooth(x.reshape(-1, 3), c).reshape(x.shape[:2])
            out[s:s + _CHUNK] = 2.0 * self.area[s:s + _CHUNK] * (g @ w)
        return out

    def smooth(self, x, c) -> np.ndarray:
        """The reconstruction of order 1 or 2 at points ``x`` of cells ``c``: the cell's taps
        (the voxel densities reaching it, mirrored at the faces) times their B-spline weights,
        one polynomial per cell: ``tree.density(x, order)``, without a descent per tap."""
        t = x - self.cells[c]
        if self.order == 1:        # cell k spans [k - 1/2, k + 1/2]: taps k - 1, k (tents)
            s = t + 0.5
            w = np.stack([1.0 - s, s], axis=-1)
        else:                      # cell k is voxel k: taps k - 1, k, k + 1 (quadratic)
            w = np.stack([0.5 * (1.0 - t) ** 2, 0.75 - (t - 0.5) ** 2, 0.5 * t ** 2], axis=-1)
        return np.einsum("mi,mj,mk,mijk->m", w[:, 0], w[:, 1], w[:, 2], self.taps[c])

    @property
    def support_area(self) -> float:
        """World area of the plane where glyphs can land."""
        return float(self.area[self.envelope > 0].sum())

    def _points(self, u):
        """Pattern rows (m, 2 or 3) -> index points in the triangles, their triangles."""
        cdf = np.cumsum(self.envelope)
        total = cdf[-1]
        target = u[:, 0] * total
        t = np.minimum(np.searchsorted(cdf, target, side="right"), cdf.size - 1)
        while True:                          # never a triangle of zero weight (rounding)
            bad = self.envelope[t] <= 0
            if not bad.any():
                break
            t[bad] = np.minimum(t[bad] + 1, cdf.size - 1)
            t[bad & (t == cdf.size - 1)] = np.flatnonzero(self.envelope > 0)[-1]
        r = np.clip((target - (cdf[t] - self.envelope[t])) / self.envelope[t], 0.0, 1.0)
        s = u[:, 1].copy()
        flip = r + s > 1.0
        r[flip], s[flip] = 1.0 - r[flip], 1.0 - s[flip]
        v = self.tri[t]
        x = v[:, 0] + r[:, None] * (v[:, 1] - v[:, 0]) + s[:, None] * (v[:, 2] - v[:, 0])
        c = self.cell_of[t]
        # the cell's own half-open box (rounding may not leave it: the density is per cell)
        x = np.clip(x, self.lo[c], np.nextafter(self.hi[c], self.lo[c]))
        return x, c

    def sample(self, n: int, pattern: str, seed):
        """``n`` index points on the plane and their pdf per unit world area; meta figures."""
        if self.order == 0:
            drawn = draw_until(n, 2, pattern, seed, self._propose0)
        else:
            drawn = draw_until(n, 3, pattern, seed, self._propose, self.acceptance)
        xs, pdf, tried = drawn.values[:, :3], drawn.values[:, 3], drawn.tried
        meta = {"plane_cells": int(self.cells.shape[0]), "plane_triangles": int(self.area.size),
                "acceptance": self.acceptance, "trials": int(tried),
                "support": (self.support_area, 2)}
        return xs, pdf, meta

    def _propose0(self, u):
        x, c = self._points(u)
        pdf = self.bound[c] / self.total
        return np.c_[x, pdf], np.ones(x.shape[0], bool)

    def _propose(self, u):
        x, c = self._points(u)
        g = self.smooth(x, c)
        return np.c_[x, g / self.total], u[:, 2] * self.bound[c] < g


def sample(tree, plane_world, index_to_world, n: int, pattern: str = "sobol", seed=0,
           order: int = 0):
    """``n`` points on the plane object's local XY plane where it cuts the volume, drawn from the
    tree's reconstruction of ``order`` restricted to it. Returns (x index points (n, 3), pdf per
    unit world area (n,), meta)."""
    return Plane(tree, plane_world, index_to_world, order).sample(n, pattern, seed)
