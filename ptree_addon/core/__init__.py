"""The probability-tree core: pure numpy, no bpy (McCool & Harwood, Graphics Interface '97).

    from ptree_addon.core import ProbabilityTree, PTreeError
    tree = ProbabilityTree.from_grid(values, bounds=None, tolerance=0.0)
    x, pdf = tree.generate(u)            # warp (N, k) uniforms onto the density
    x, pdf = tree.unify(u, fixed)        # conditional sampling on a fixed plane (exact)
    x, joint, total = tree.slab(u, axis, lo, hi)   # a slab lo <= x[axis] <= hi, every order
    x = tree.sample(n, seed=1, pattern="sobol")
"""
from .errors import EmptySlabError, PTreeError
from .patterns import PATTERNS, jitter_points, random_points, sobol_points
from .tree import ProbabilityTree

__all__ = ["ProbabilityTree", "PTreeError", "EmptySlabError", "PATTERNS", "random_points",
           "jitter_points", "sobol_points"]
