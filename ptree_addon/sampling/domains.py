"""The sampling domains: where one scatter's glyphs may land, each one registered object with one
protocol, as pbrt-v4's Sample/PDF pairs: ``sample`` returns index-space positions and the pdf of
each, per unit of world measure of the domain (volume, or area on a plane), and ``support``
the measure the glyphs fill, for the glyph spacing.

    volume   the whole tree (``ProbabilityTree.sample``)
    slice    a plane at a fixed index coordinate, from the exact conditional (``unify``)
    slab     a slab about such a plane (``ProbabilityTree.slab``)
    plane    a plane object's plane at any angle (``plane_slice``)
    region   inside an object's box, a camera's frustum or a slab about a plane object
             (``regions``: the count exact inside it)

``choose`` picks the first registered domain whose ``chosen`` holds for the scatter (the region
and plane domains come first: they are asked for explicitly); ``pipeline.scatter`` calls it
and never tests the settings itself. A new domain is one ``register(Domain(...))``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from ..core import PTreeError, curve, patterns
from ..io.errors import BudgetError
from ..io.memory import FIX, size_text
from ..io.placement import measure
from . import plane_slice, regions

AXES = ("X", "Y", "Z")


@dataclass(frozen=True)
class Where:
    """What one scatter asks for besides its settings: the placement and the geometry."""
    index_to_world: np.ndarray
    plane: Optional[np.ndarray] = None           # a plane object's world matrix
    region: Optional["regions.Region"] = None    # a world region


@dataclass(frozen=True)
class Drawn:
    """Index-space points, their world pdf, the dimension it is a density over, and figures."""
    x: np.ndarray
    pdf: np.ndarray
    dim: int
    meta: dict


@dataclass(frozen=True)
class Domain:
    name: str
    chosen: Callable[..., bool]                  # (settings, Where) -> this domain
    sample: Callable[..., Drawn]                 # (built, settings, n, Where) -> Drawn
    # (built, settings, Where) -> (world measure glyphs fill, its dimension)
    support: Callable[..., tuple]


DOMAINS: dict = {}


def register(domain: Domain, before: Optional[str] = None) -> Domain:
    """Add ``domain`` last, or just before the domain named ``before`` (asked first)."""
    if not isinstance(domain, Domain):
        raise PTreeError(f"register takes a Domain, got {type(domain).__name__}")
    if before is not None and before not in DOMAINS:
        raise PTreeError(f"no sampling domain {before!r} to register before: {list(DOMAINS)}")
    items = [(k, d) for k, d in DOMAINS.items() if k != domain.name]
    at = len(items) if before is None else [k for k, _ in items].index(before)
    items.insert(at, (domain.name, domain))
    DOMAINS.clear()
    DOMAINS.update(items)
    return domain


def unregister(name: str) -> None:
    DOMAINS.pop(name, None)


def choose(s, where: Where) -> Domain:
    for d in DOMAINS.values():
        if d.chosen(s, where):
            return d
    raise PTreeError("no sampling domain takes this scatter")      # volume takes every one


def uniforms(s, n: int, d: int) -> np.ndarray:
    """``n`` points of the scatter's pattern in [0, 1)^d (its seed resolved)."""
    return patterns.points(s.pattern, n, max(d, 1), patterns.resolve_seed(s.seed))[:, :d]


# ------------------------------------------------------------------------ the built-in five
def _volume(built, s, n, w: Where) -> Drawn:
    tree = built.tree
    if s.pattern == "curve" and not tree.has_table("curve"):
        need = curve.full_table_bytes(tree.shape, built.support_voxels)
        if not built.affords(need):          # refused before it is made (issue 26)
            raise BudgetError(f"the Hilbert curve pattern's table of this volume takes about "
                              f"{size_text(need)} beside the tree, over the memory budget; "
                              f"choose the Sobol' pattern, or {FIX}", 0)
    x, pdf = tree.sample(n, seed=s.seed, pattern=s.pattern, return_pdf=True, order=int(s.order))
    return Drawn(x, pdf / measure(w.index_to_world, range(tree.k)), tree.k, {})


def _volume_support(built, s, w: Where) -> tuple:
    k = built.tree.k
    return built.support_voxels * measure(w.index_to_world, range(k)), k


def _axis_layer(built, s):
    tree = built.tree
    a = AXES.index(s.slice_axis)
    na = tree.shape[a]
    pos = float(s.slice_position) * na
    return a, na, min(pos, np.nextafter(float(na), 0.0))   # the far face: the last layer's


def _slice(built, s, n, w: Where) -> Drawn:
    """A plane at a fixed index coordinate, exact: the joint over the marginal (``unify``)."""
    tree = built.tree
    a, _, pos = _axis_layer(built, s)
    free = [b for b in range(tree.k) if b != a]
    fixed = np.full(tree.k, np.nan)
    fixed[a] = pos
    order = int(s.order)
    x, joint = tree.unify(uniforms(s, n, len(free)), fixed, order=order)
    marg = tree.marginal(fixed, order=order)
    return Drawn(x, joint / marg / measure(w.index_to_world, free), tree.k - 1, {})


def _slice_support(built, s, w: Where) -> tuple:
    tree = built.tree
    a = AXES.index(s.slice_axis)
    layer = min(int(float(s.slice_position) * tree.shape[a]), tree.shape[a] - 1)
    cut = built.importance[tuple(slice(layer, layer + 1) if b == a else slice(None)
                                 for b in range(tree.k))]     # an array or a brick tree's
    free = [b for b in range(tree.k) if b != a]
    return int(np.count_nonzero(cut)) * measure(w.index_to_world, free), tree.k - 1


def _slab(built, s, n, w: Where) -> Drawn:
    """A slab about an axis plane, exact (``ProbabilityTree.slab``)."""
    tree = built.tree
    a, na, pos = _axis_layer(built, s)
    half = 0.5 * float(s.slab) * na
    lo, hi = max(0.0, pos - half), min(float(na), pos + half)
    try:
        x, joint, total = tree.slab(uniforms(s, n, tree.k), a, lo, hi, order=int(s.order))
    except PTreeError as e:
        raise PTreeError(f"the slab {s.slice_axis} = {s.slice_position:g} +- {s.slab / 2:g}: "
                         f"{e}") from None
    free = [b for b in range(tree.k) if b != a]
    M = w.index_to_world
    return Drawn(x, joint / total / (measure(M, free) * measure(M, [a])), tree.k, {})


def _plane(built, s, n, w: Where) -> Drawn:
    x, pdf, extra = plane_slice.sample(built.tree, w.plane, w.index_to_world, n, s.pattern,
                                       s.seed, int(s.order))
    return Drawn(x, pdf, built.tree.k - 1, extra)


def _region(built, s, n, w: Where) -> Drawn:
    x, pdf, extra = regions.sample(built.tree, built.importance, w.region, w.index_to_world, n,
                                   s.pattern, s.seed, int(s.order))
    return Drawn(x, pdf, built.tree.k, extra)


def _measured(built, s, w: Where) -> tuple:
    raise PTreeError("a plane or region scatter's support is in its figures (meta['support'])")


register(Domain("region", lambda s, w: w.region is not None, _region, _measured))
register(Domain("plane", lambda s, w: w.plane is not None, _plane, _measured))
register(Domain("volume", lambda s, w: s.slice_axis is None, _volume, _volume_support))
register(Domain("slice", lambda s, w: s.slab <= 0.0, _slice, _slice_support))
register(Domain("slab", lambda s, w: True, _slab, _slice_support))
