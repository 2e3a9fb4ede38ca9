"""Scalar grid -> the importance the probability tree samples and the directions glyphs take.

McCool & Harwood, "Probability Trees" (GI '97), section 9: the importance is the scalar value
(Figure 9), a Gaussian band about an isovalue (Figure 10), or the gradient magnitude; glyphs are
oriented by the gradient "estimated according to the 3x3 operator given in [26]" (Zucker & Hummel,
"A three dimensional edge operator", PAMI 3(3), 1981).

Conventions (the same as ``ptree_addon.io.grid.Grid``):

* A grid is a dense numpy array of shape (nx,), (nx, ny) or (nx, ny, nz), axis 0 = x. Voxel
  (i, j, k) spans [i, i+1) x [j, j+1) x [k, k+1) in index space, so its centre is at
  (i + 0.5, j + 0.5, k + 0.5). A per-voxel quantity (value, gradient) belongs to the centre.
* ``spacing`` is the voxel size per axis in world units (a number or one per axis; default 1).
  Gradients are per world unit: d/dx = (d/di) / spacing_x.
* Outputs are float32 (the add-on's grid type); arithmetic that could overflow or lose the
  answer in float32 is done in float64 and then stored.
* The sampler normalises the importance itself, so its overall scale does not matter: only its
  shape (ratios between voxels) changes where glyphs land.
* Bad input raises ``FieldError`` (a ``PTreeError``, hence a ``ValueError``) naming the bad value
  and the way out. NaN or infinite input is always an error, never silently propagated.

Large grids are processed in slabs along axis 0, so besides the result only a few megabytes of
scratch are used (a 256^3 gradient needs its 192 MB output and little else).

Modules, one purpose each: ``checks`` (``FieldError`` and the shared validation), ``modes``
(the importance modes' registry: each mode's raw importance, its settings, its zero-importance
hint), ``importance`` (a mode, then the clamp / gamma remap), ``gradient`` (the Zucker-Hummel
field, ``gradient_at``, ``whole_gradient_pays``), ``lookup``
(``sample_at``, ``trilinear_at`` and their corner weights) and ``orientation``. Use them through
this package: ``from ptree_addon import fields; fields.importance(...)``.
"""
from __future__ import annotations

# (the functions importance and orientation shadow their modules' names here, on purpose:
# fields.importance is the function, as it was before the package)
from .checks import FieldError
from .gradient import gradient_at, whole_gradient_pays, zucker_hummel_gradient
from . import modes
from .importance import NEGATIVES, clipped_negatives, contour_level, importance
from .lookup import sample_at, trilinear_at
from .orientation import ORIENT, orientation

__all__ = ["FieldError", "modes", "NEGATIVES", "ORIENT", "importance", "contour_level",
           "clipped_negatives",
           "zucker_hummel_gradient", "orientation", "sample_at", "trilinear_at", "gradient_at",
           "whole_gradient_pays"]
