"""Scatter only where one looks: the tree's density restricted to a box or a camera's view, with
the count exact inside it. Pure numpy; regions come in as world-space corners and the volume's
placement as its index -> world matrix (``blender/regions.py`` makes them from objects).

How it is sampled. The region's corners, carried to index space, give the enclosing voxel box
(clipped to the grid, grown by one voxel for smoothing orders 1 and 2, whose reconstruction
reaches one voxel). A tree is built over that crop only, from the tree's own voxel densities:
its cost follows the region, and the rest of the volume costs nothing. It is sampled with the
scatter's order, and points outside the true region (the partial voxels at its edges, or the
corners of the crop a rotated box or a frustum does not fill) are rejected and redrawn until
exactly N are inside: the conditional of a density is the density restricted and renormalised,
so what is kept is drawn from it exactly (the crop's density equals the volume's on the region:
the one-voxel margin takes the crop's own face mirroring).

The pdf is the conditional density per unit world volume. For a box aligned with the volume's
axes its normaliser, the tree's mass in the box, is exact (a separable sum of B-spline
integrals). For a rotated box or a frustum it is the crop's mass times the acceptance over at
least ``MIN_TRIALS`` pattern points (meta["mass_estimated"] and its binomial standard error).
Cost: the crop, plus 1 / acceptance proposals per glyph (meta["acceptance"]).
"""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..core import ProbabilityTree, PTreeError
from ..core import patterns
from ..core.bspline import kernel_cdf

MIN_TRIALS = 1 << 16            # pattern points behind an estimated normaliser
MIN_ACCEPTANCE = 1e-4           # below: refused (the region holds almost none of its crop)
KINDS = ("BOX", "FRUSTUM", "SLAB")


class RegionError(PTreeError):
    """The region is degenerate, misses the volume, or holds no glyph density."""


# ------------------------------------------------------------------------------ the rejection
@dataclass
class Drawn:
    values: np.ndarray      # (n, w): the proposer's rows of the first n accepted points
    tried: int              # pattern points up to and including the n-th accepted
    evaluated: int          # pattern points proposed in all
    accepted: int           # of those, accepted


def _permutation(m: int, seed: int) -> np.ndarray:
    return np.argsort(patterns.uniform_bits(m, seed, stream=7919), kind="stable")


def draw_until(n: int, d: int, pattern: str, seed, propose, acceptance: float = 1.0,
               min_trials: int = 0) -> Drawn:
    """The first ``n`` accepted of a pattern's points: ``propose(u)`` maps (m, d) uniforms to
    (values (m, w), accepted (m,)). Sobol' and random points are nested (the first rows do not
    depend on how many are asked for), so asking for more re-proposes the same prefix; jittered
    strata are not, so they are shuffled first (a prefix of them is not spatially biased)."""
    seed = patterns.resolve_seed(seed)
    m = max(int(math.ceil(1.05 * n / max(acceptance, MIN_ACCEPTANCE))) + 32, min_trials, 1)
    while True:
        u = patterns.points(pattern, m, d, seed)
        if pattern == "jitter":
            u = u[_permutation(m, seed)]
        values, ok = propose(u)
        hits = np.flatnonzero(ok)
        if hits.size >= n:
            return Drawn(values[hits[:n]], int(hits[n - 1]) + 1 if n else 0, m, int(hits.size))
        rate = hits.size / m
        if m >= 64 and rate < MIN_ACCEPTANCE:
            raise RegionError(f"only {hits.size} of {m} proposals fell inside (acceptance "
                              f"{rate:.2g}): the region holds almost none of the density "
                              "around it")
        m = int(math.ceil(m * min(max(1.1 * n / max(hits.size, 1), 1.5), 64.0)))


# ------------------------------------------------------------------------------ the regions
@dataclass(frozen=True)
class Region:
    """A convex region: ``normals @ x <= offsets`` (outward normals), and ``corners``: points
    whose convex hull is the region (a box's or a view's 8, ``corners[4 i + 2 j + k]`` with bits
    i, j, k along its edges; a slab's vertices where it cuts the volume)."""
    kind: str
    normals: np.ndarray
    offsets: np.ndarray
    corners: Optional[np.ndarray] = None
    label: str = ""

    def contains(self, x: np.ndarray) -> np.ndarray:
        return np.all(x @ self.normals.T <= self.offsets, axis=1)

    def mapped(self, M: np.ndarray) -> "Region":
        """The region in the coordinates x of which ``M`` maps to this region's (world = M x)."""
        A, t = M[:3, :3], M[:3, 3]
        corners = None
        if self.corners is not None:
            corners = (self.corners - t) @ np.linalg.inv(A).T
        return Region(self.kind, self.normals @ A, self.offsets - self.normals @ t, corners,
                      self.label)

    def axis_box(self, rtol: float = 1e-9):
        """(lo, hi) when every face is normal to a coordinate axis (a box along the axes, an
        orthographic view along one, a slab across one), else None."""
        if self.corners is None:
            return None
        N = np.abs(self.normals)
        if np.any((N > rtol * N.max(1, keepdims=True)).sum(1) != 1):
            return None
        return self.corners.min(0), self.corners.max(0)


def hexahedron(corners, kind: str = "BOX", label: str = "") -> Region:
    """A convex hexahedron from its 8 corners (``corners[4 i + 2 j + k]``)."""
    c = np.asarray(corners, dtype=np.float64).reshape(8, 3)
    if not np.all(np.isfinite(c)):
        raise RegionError(f"the region {label!r} has non-finite corners")
    centre = c.mean(0)
    normals, offsets = [], []
    for axis in range(3):
        bit = 1 << (2 - axis)
        for side in (0, 1):
            face = c[[i for i in range(8) if bool(i & bit) == bool(side)]]
            # the face's corners in cyclic order: (0, 0), (0, 1), (1, 1), (1, 0) in the other bits
            ring = face[[0, 1, 3, 2]]
            nrm = np.zeros(3)
            for a in range(4):               # Newell's normal: robust for any 4-gon
                p, q = ring[a], ring[(a + 1) % 4]
                nrm += np.cross(p, q)
            scale = np.linalg.norm(nrm)
            if not scale > 1e-12 * max(np.ptp(c, axis=0).max(), 1e-300) ** 2:
                raise RegionError(f"the region {label!r} is flat (a box or view of zero "
                                  "thickness): it holds no volume")
            nrm /= scale
            off = float(nrm @ face.mean(0))
            if nrm @ centre > off:           # outward
                nrm, off = -nrm, -off
            normals.append(nrm)
            offsets.append(off)
    return Region(kind, np.array(normals), np.array(offsets), c, label)


def box(matrix_world, bb_min, bb_max, label: str = "") -> Region:
    """An object's local bounding box [bb_min, bb_max] placed by its world matrix."""
    lo, hi = np.asarray(bb_min, float), np.asarray(bb_max, float)
    bits = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], float)
    local = lo + bits * (hi - lo)
    M = np.asarray(matrix_world, dtype=np.float64)
    return hexahedron(local @ M[:3, :3].T + M[:3, 3], "BOX", label)


def frustum(near_corners, far_corners, label: str = "") -> Region:
    """A view between its near and far rectangles, each 4 corners in the order (-x -y), (-x +y),
    (+x -y), (+x +y) of the view."""
    n = np.asarray(near_corners, float).reshape(4, 3)
    f = np.asarray(far_corners, float).reshape(4, 3)
    corners = np.empty((8, 3))
    for i, (ix, iy) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
        corners[4 * ix + 2 * iy] = n[i]
        corners[4 * ix + 2 * iy + 1] = f[i]
    return hexahedron(corners, "FRUSTUM", label)


def slab(plane_world, index_to_world, shape, fraction: float) -> Region:
    """The slab of ``fraction`` of the volume's world extent across a plane object's local XY
    plane, where it cuts the volume (a plane scatter with Slab > 0)."""
    P = np.asarray(plane_world, dtype=np.float64)
    M = np.asarray(index_to_world, dtype=np.float64)
    nrm = np.cross(P[:3, 0], P[:3, 1])
    if not np.linalg.norm(nrm) > 0:
        raise RegionError("the plane object is degenerate (its local X and Y axes are parallel "
                          "or scaled to 0): it defines no plane")
    nrm /= np.linalg.norm(nrm)
    bits = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], float)
    box = bits * np.asarray(shape, float)                       # the volume's corners (index)
    world = box @ M[:3, :3].T + M[:3, 3]
    h = world @ nrm
    half = 0.5 * float(fraction) * float(np.ptp(h))
    centre = float(P[:3, 3] @ nrm)
    # the slab's vertices in the volume: corners inside, and where its faces cross the edges
    pts = [world[np.abs(h - centre) <= half]]
    edges = [(i, i | b) for b in (1, 2, 4) for i in range(8) if not i & b]
    for level in (centre - half, centre + half):
        for i, j in edges:
            if (h[i] - level) * (h[j] - level) <= 0 and h[i] != h[j]:
                t = (level - h[i]) / (h[j] - h[i])
                pts.append((world[i] + t * (world[j] - world[i]))[None])
    hull = np.concatenate(pts)
    if hull.shape[0] == 0:
        raise RegionError("the slab about the plane does not meet the volume: move the plane "
                          "object into the volume's box")
    return Region("SLAB", np.array([nrm, -nrm]), np.array([centre + half, half - centre]),
                  hull, "slab")


# --------------------------------------------------------------------------------- sampling
def axis_weights(j0: int, j1: int, n: int, lo: float, hi: float, order: int) -> np.ndarray:
    """Per voxel j in [j0, j1) of an axis of n: the integral over [lo, hi] of its kernel, with
    its images mirrored at the volume's faces (the reconstruction's boundary rule)."""
    c = np.arange(j0, j1) + 0.5
    w = np.zeros(c.size)
    for centre in (c, -c, 2.0 * n - c):
        w += kernel_cdf(hi - centre, order) - kernel_cdf(lo - centre, order)
    return w


_SUBTREES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def crop_tree(tree, importance, j0, j1):
    """The tree's density over the voxel box [j0, j1) as a tree of its own (kept, a few per
    tree) and the crop's voxel densities. From the importance when the tree is exact (tolerance
    0: its density is the importance normalised), else from the tree per voxel."""
    key = (tuple(int(a) for a in j0), tuple(int(b) for b in j1))
    kept = _SUBTREES.setdefault(tree, {})
    if key in kept:
        return kept[key]
    sl = tuple(slice(int(a), int(b)) for a, b in zip(j0, j1))
    if importance is not None and tree.tolerance == 0:
        sub = np.asarray(importance[sl], dtype=np.float64)
    else:
        axes = [np.arange(int(a), int(b)) + 0.5 for a, b in zip(j0, j1)]
        centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(axes))
        sub = tree.density(centres).reshape(tuple(int(b - a) for a, b in zip(j0, j1)))
    if not sub.any():
        raise RegionError("the region holds no glyph density: move it over the data")
    whole = all(int(a) == 0 and int(b) == n for a, b, n in zip(j0, j1, tree.shape))
    if whole:                 # the whole grid: the tree itself, nothing to build
        made = (tree, sub)
    else:
        bounds = np.stack([np.asarray(j0, float), np.asarray(j1, float)], axis=1)
        made = (ProbabilityTree.from_grid(sub, bounds=bounds), sub)
    if len(kept) >= 4:
        kept.pop(next(iter(kept)))
    kept[key] = made
    return made


def sample(tree, importance, region: Region, index_to_world, n: int, pattern: str = "sobol",
           seed=0, order: int = 0):
    """``n`` index points of the tree's density (reconstruction ``order``) restricted to the
    world ``region``, and their pdf per unit world volume; meta figures."""
    M = np.asarray(index_to_world, dtype=np.float64)
    det = abs(float(np.linalg.det(M[:3, :3])))
    if not det > 0:
        raise RegionError("the volume's placement is degenerate (scaled to 0)")
    R = region.mapped(M)
    k, shape = tree.k, np.array(tree.shape)
    if k != 3:
        raise RegionError(f"regions restrict a 3D volume; this grid is {k}D")
    if R.corners is not None:
        lo, hi = np.maximum(R.corners.min(0), 0.0), np.minimum(R.corners.max(0), shape)
    else:
        lo, hi = np.zeros(3), shape.astype(float)
    if np.any(hi <= lo):
        raise RegionError(f"the region {region.label!r} does not meet the volume: move it "
                          "into the volume's box")
    aligned = R.axis_box()
    margin = 1 if order else 0
    i0 = np.clip(np.floor(lo).astype(int), 0, shape - 1)
    i1 = np.clip(np.ceil(hi).astype(int), i0 + 1, shape)
    j0, j1 = np.maximum(i0 - margin, 0), np.minimum(i1 + margin, shape)
    sub, values = crop_tree(tree, importance, j0, j1)
    if aligned is not None:
        blo, bhi = np.maximum(aligned[0], 0.0), np.minimum(aligned[1], shape)
        inside = lambda x: np.all((x >= blo) & (x <= bhi), axis=1)   # noqa: E731
    else:
        inside = R.contains
    d = k

    def propose(u):
        x, pdf = sub.generate(u, order=order)
        return np.c_[x, pdf], inside(x)

    crop_volume = float(np.prod(j1 - j0))
    guess = float(np.prod(hi - lo)) / crop_volume
    drawn = draw_until(n, d, pattern, seed, propose, guess,
                       min_trials=0 if aligned is not None else MIN_TRIALS)
    meta = {"region": region.kind, "crop": (j0.tolist(), j1.tolist()),
            "crop_voxels": int(np.prod(j1 - j0)), "acceptance": n / max(drawn.tried, 1),
            "trials": drawn.tried}
    box = (blo, bhi) if aligned is not None else None
    mass, occupied = _mass(values, drawn, box, j0, j1, shape, order, meta)
    if not mass > 0:
        raise RegionError(f"the region {region.label!r} holds no glyph density")
    meta["mass"] = mass
    meta["support"] = (max(occupied, 1e-12) * det, 3)
    x = drawn.values[:, :3]
    return x, drawn.values[:, 3] / mass / det, meta


def _mass(values, drawn, box, j0, j1, shape, order, meta):
    """The region's share of the density and the occupied voxels in it: exact for a ``box``
    along the axes (a separable sum of B-spline integrals), else estimated from the draws
    (with its relative standard error in ``meta``)."""
    total = float(values.sum())
    if box is not None:
        blo, bhi = box
        W = [axis_weights(int(j0[a]), int(j1[a]), int(shape[a]), float(blo[a]), float(bhi[a]),
                          order) for a in range(3)]
        mass = float(np.einsum("ijk,i,j,k->", values, *W)) / total
        occupied = float(np.einsum("ijk,i,j,k->", (values > 0).astype(float),
                                   *[axis_weights(int(j0[a]), int(j1[a]), int(shape[a]),
                                                  float(blo[a]), float(bhi[a]), 0)
                                     for a in range(3)]))
        meta["mass_estimated"] = False
    else:
        mass = drawn.accepted / drawn.evaluated
        meta["mass_estimated"] = True
        meta["mass_rel_stderr"] = math.sqrt(max(1.0 - mass, 0.0) / (mass * drawn.evaluated))
        occupied = float(np.count_nonzero(values)) * drawn.accepted / drawn.evaluated
    return mass, occupied
